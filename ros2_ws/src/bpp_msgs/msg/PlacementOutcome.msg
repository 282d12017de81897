# What became of one box. Every box that enters the cell gets exactly one outcome.
uint8 PLACED = 0
uint8 REJECTED_NO_FIT = 1
uint8 REJECTED_INVALID = 2
uint8 FELL = 3
uint8 TOPPLED = 4
uint8 ARM_FAILED = 5

std_msgs/Header header
string box_id
uint32 container_id
uint8 status
# Human-readable reason, always set for a status other than PLACED.
string reason
# Box-centre poses in the container frame: as planned and as settled after physics (m).
geometry_msgs/Pose planned_pose
geometry_msgs/Pose settled_pose
# Distance between planned and settled centre (m).
float64 displacement
# Angle between the box's settled up axis and the container's z axis (rad).
float64 tilt

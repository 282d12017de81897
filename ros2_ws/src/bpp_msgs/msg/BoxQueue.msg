# The k boxes visible on the conveyor, in arrival order.
# boxes[0] is the next box to pack; when at_pick_station is true it waits at pick_pose.
std_msgs/Header header
Box[] boxes
bool at_pick_station
# Pose of boxes[0]'s top-face centre, frame given in its header (REP 103: x forward, z up).
geometry_msgs/PoseStamped pick_pose

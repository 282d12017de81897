# Where one parcel is now.
uint8 ON_CONVEYOR = 0
uint8 AT_PICK_STATION = 1
uint8 GRASPED = 2
uint8 IN_CONTAINER = 3
uint8 FALLEN = 4

string box_id
uint8 state
# Box-centre pose in header.frame_id of the enclosing ParcelStates (m).
geometry_msgs/Pose pose

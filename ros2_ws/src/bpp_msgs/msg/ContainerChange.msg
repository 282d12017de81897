# A container closed and replaced by an empty one in the same slot (frame container_<slot>).
# Container ids grow with each change: the smaller, the older.
std_msgs/Header header
uint32 slot
# The container that left the cell, with its parcels.
uint32 closed_id
uint32 boxes
# Packed volume of its parcels resting inside / container volume, in [0, 1].
float64 utilization
# The empty container now in the slot, and the simulated time it is in place (the arm waits).
uint32 new_id
builtin_interfaces/Time ready_at

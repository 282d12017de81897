# Running account of one container's episode.
std_msgs/Header header
uint32 container_id
# Packed volume of boxes resting inside / container volume, in [0, 1].
float64 utilization
uint32 boxes_placed
# Counts per outcome status since the last reset (all containers' boxes are in arrived).
uint32 arrived
uint32 placed
uint32 rejected_no_fit
uint32 rejected_invalid
uint32 fell
uint32 toppled
uint32 arm_failed

# A placement decision: where one box goes. Published by the agent before execution.
# header.frame_id is the container frame (origin at the inner floor corner, x along the
# container length, y along its width, z up, REP 103).
std_msgs/Header header
string box_id
uint32 container_id
# Pose of the box centre in the container frame (m); its yaw carries the chosen orientation.
geometry_msgs/Pose pose
# Extents of the box along the container axes after rotation (m).
geometry_msgs/Vector3 extents
# Index of the chosen action in the candidate list the policy saw.
int32 candidate_index
# Q-value or heuristic score of the chosen candidate (higher is better).
float64 score
# Name of the policy that decided (e.g. dqn, dbl, first-fit).
string policy

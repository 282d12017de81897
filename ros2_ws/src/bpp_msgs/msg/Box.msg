# A parcel as the cell knows it. SI units.
# The id is unique within an episode; every box that enters the cell is accounted for by it.
string id
# Extents along the box's own axes before any rotation: x = length, y = width, z = height (m).
geometry_msgs/Vector3 size
# Mass in kg; 0 when unknown (consumers then assume a density).
float64 mass

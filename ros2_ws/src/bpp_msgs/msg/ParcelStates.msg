# Every parcel in the cell, published by the cell at a fixed rate.
std_msgs/Header header
ParcelState[] parcels

cmake_minimum_required(VERSION 3.8)
project(bpp_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ArmLockstep.msg"
  "msg/Box.msg"
  "msg/BoxQueue.msg"
  "msg/ContainerChange.msg"
  "msg/Placement.msg"
  "msg/PlacementOutcome.msg"
  "msg/PackingState.msg"
  "msg/ParcelState.msg"
  "msg/ParcelStates.msg"
  "srv/SpawnBox.srv"
  "srv/ResetCell.srv"
  "srv/ChangeContainer.srv"
  "action/ExecutePlacement.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

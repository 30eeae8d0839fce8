cmake_minimum_required(VERSION 3.16)
project(balloon_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

set(MSG_FILES
  msg/PlantState.msg
  msg/ActuatorCommand.msg
  msg/ActuatorState.msg
  msg/StarTracker.msg
  msg/Encoder.msg
  msg/DisturbanceTruth.msg
  msg/EstimatorState.msg
  msg/ControllerStatus.msg
  msg/DropStatus.msg
  msg/ReleaseCommand.msg
  msg/ReleaseTruth.msg
  msg/SensorSync.msg
  msg/SensorTruth.msg
  msg/Progress.msg
)

rosidl_generate_interfaces(${PROJECT_NAME}
  ${MSG_FILES}
  DEPENDENCIES std_msgs geometry_msgs builtin_interfaces
)

# rosidl installs the .msg files to share/balloon_msgs/msg; the recorder embeds
# them in bags from there.

ament_export_dependencies(rosidl_default_runtime)
ament_package()

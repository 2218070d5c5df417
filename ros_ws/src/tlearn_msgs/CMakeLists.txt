cmake_minimum_required(VERSION 3.8)
project(tlearn_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Action.msg"
  "msg/BatchAction.msg"
  "msg/BatchEpisodeStats.msg"
  "msg/BatchObservation.msg"
  "msg/ConvergenceReference.msg"
  "msg/EnvSpec.msg"
  "msg/EnvStats.msg"
  "msg/EpisodeStats.msg"
  "msg/GoalState.msg"
  "msg/Observation.msg"
  "srv/LoadTable.srv"
  "srv/Reset.srv"
  "srv/SaveTable.srv"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)

ament_package()

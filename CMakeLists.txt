cmake_minimum_required(VERSION 3.20)
# C and C++ stay enabled: rosidl builds the message type support libraries in them.
project(fjr C CXX)

find_package(ament_cmake REQUIRED)
find_package(ament_cmake_python REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

# Messages, importable as `fjr.msg`. No Python package named `fjr` may exist in this
# repo: it would collide with the generated one (ros2/rosidl_python#141).
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ConstraintState.msg"
  "msg/ControllerState.msg"
  DEPENDENCIES std_msgs builtin_interfaces
)

# Python packages of the nodes, installed beside the generated `fjr` package.
ament_python_install_package(fjr_common)
ament_python_install_package(fjr_plant)
ament_python_install_package(fjr_control)

# Executables where `ros2 run fjr <exe>` looks for them: <prefix>/lib/fjr/<exe>.
file(GLOB FJR_SCRIPTS CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/scripts/*")
install(PROGRAMS ${FJR_SCRIPTS} DESTINATION lib/${PROJECT_NAME})

# Configuration files; the folder is created even while config/ holds no file (git does
# not keep empty folders, so a fresh clone may have none).
install(DIRECTORY DESTINATION share/${PROJECT_NAME}/config)
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/config")
  install(DIRECTORY config/ DESTINATION share/${PROJECT_NAME}/config)
endif()

# The venv that serves as the ROS prefix lives inside this source tree (.venv/), so
# numpy's include dir, which rosidl_generator_py puts in the INTERFACE_INCLUDE_DIRECTORIES
# of fjr__rosidl_generator_py, is a source-tree path, and CMake refuses to export a target
# with one ("... which is prefixed in the source directory"). Keep such paths for the
# build tree only. On a real ROS install nothing matches and this changes nothing.
get_directory_property(_fjr_targets BUILDSYSTEM_TARGETS)
foreach(_target IN LISTS _fjr_targets)
  get_target_property(_type ${_target} TYPE)
  if(_type STREQUAL "UTILITY")
    continue()
  endif()
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _dirs)
    continue()
  endif()
  set(_new_dirs)
  foreach(_dir IN LISTS _dirs)
    if(IS_ABSOLUTE "${_dir}")
      cmake_path(IS_PREFIX CMAKE_CURRENT_SOURCE_DIR "${_dir}" NORMALIZE _in_source)
      if(_in_source)
        set(_dir "$<BUILD_INTERFACE:${_dir}>")
      endif()
    endif()
    list(APPEND _new_dirs "${_dir}")
  endforeach()
  set_property(TARGET ${_target} PROPERTY INTERFACE_INCLUDE_DIRECTORIES "${_new_dirs}")
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()

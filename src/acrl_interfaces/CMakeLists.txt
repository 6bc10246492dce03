cmake_minimum_required(VERSION 3.16)
project(acrl_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

# The pip wheels' CMake configs name the wheel builder's Python headers
# (/opt/python/cp311-cp311/include/python3.11) in their Python typesupport targets, which
# stops CMake at the generate step ("includes non-existent path"). Point them at this
# interpreter's headers instead.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development)
foreach(target
    std_msgs::std_msgs__rosidl_generator_py
    builtin_interfaces::builtin_interfaces__rosidl_generator_py)
  if(TARGET ${target})
    get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
    list(FILTER dirs EXCLUDE REGEX "^/opt/python/")
    list(APPEND dirs ${Python3_INCLUDE_DIRS})
    set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${dirs}")
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/StepAuth.msg"
  "msg/StepValues.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

cmake_minimum_required(VERSION 3.16)
project(irld_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(nav_msgs REQUIRED)

# IRLD_MSGS_PYTHON_ONLY (scripts/setup.sh sets it for the venv, where only rclpy uses the
# types): skip the C++ generator and type supports, a third of the build.
option(IRLD_MSGS_PYTHON_ONLY "generate the C and Python interfaces only" OFF)
if(IRLD_MSGS_PYTHON_ONLY)
  set(_kept "")
  foreach(_extension ${AMENT_EXTENSIONS_rosidl_generate_idl_interfaces})
    if(NOT _extension MATCHES "^rosidl_(generator|typesupport|typesupport_fastrtps|typesupport_introspection)_cpp:")
      list(APPEND _kept "${_extension}")
    endif()
  endforeach()
  set(AMENT_EXTENSIONS_rosidl_generate_idl_interfaces "${_kept}")
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PersonModel.msg"
  "srv/GetCapability.srv"
  "srv/EvaluatePath.srv"
  DEPENDENCIES std_msgs geometry_msgs nav_msgs
)

# The ros-jazzy-* PyPI wheels export their `<pkg>__rosidl_generator_py` targets with the
# wheel builder's Python and NumPy include directories (/opt/python/cp311-cp311/...), which
# do not exist here: point those imported targets at this Python's headers instead.  On a
# ROS machine (apt or source builds) the directories exist and nothing is changed.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
get_directory_property(imported IMPORTED_TARGETS)
foreach(target ${imported})
  if(target MATCHES "__rosidl_generator_py$")
    get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
    if(dirs)
      set(fixed "")
      foreach(dir ${dirs})
        if(EXISTS "${dir}")
          list(APPEND fixed "${dir}")
        elseif(dir MATCHES "numpy")
          list(APPEND fixed "${Python3_NumPy_INCLUDE_DIRS}")
        elseif(dir MATCHES "include/python3")
          list(APPEND fixed "${Python3_INCLUDE_DIRS}")
        endif()
      endforeach()
      list(REMOVE_DUPLICATES fixed)
      set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${fixed}")
    endif()
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()

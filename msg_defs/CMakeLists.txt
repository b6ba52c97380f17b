# snce_nav_msgs: an ordinary ament_cmake interface package (colcon build in a ROS 2 workspace), which
# also builds from the pip-installed ROS 2 wheels through scikit-build-core (`pip install ./msg_defs`).
# The blocks marked "pip wheels" are no-ops inside a sourced ROS 2 install.
cmake_minimum_required(VERSION 3.16)
project(snce_nav_msgs)

if(NOT CMAKE_C_STANDARD)
  set(CMAKE_C_STANDARD 99)
endif()
if(NOT CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 17)
endif()

# pip wheels: the ROS 2 wheels put their CMake packages under <prefix>/share of the environment they are
# installed in (the venv, or pip's build-isolation overlay), which CMake only searches when <prefix>/bin is
# on PATH. Under scikit-build-core, ask the build's Python where ament_package (a wheel of the same set) lives.
if(DEFINED SKBUILD)
  find_package(ament_cmake QUIET)
  if(NOT ament_cmake_FOUND)
    execute_process(
      COMMAND "${Python_EXECUTABLE}" -c
        "import ament_package, pathlib; print(pathlib.Path(ament_package.__file__).resolve().parents[4])"
      OUTPUT_VARIABLE _snce_wheel_prefix OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _snce_rc)
    if(_snce_rc EQUAL 0)
      list(APPEND CMAKE_PREFIX_PATH "${_snce_wheel_prefix}")
    endif()
  endif()
endif()
find_package(ament_cmake REQUIRED)

# pip wheels (work-around 3): nothing sourced a setup script, so AMENT_PREFIX_PATH is unset (always so
# under pip's build isolation). rosidl looks type supports up in the ament index, so point it at the prefix
# that ament_cmake came from (<prefix>/share/ament_cmake/cmake).
if("$ENV{AMENT_PREFIX_PATH}" STREQUAL "")
  get_filename_component(_snce_ament_prefix "${ament_cmake_DIR}/../../.." ABSOLUTE)
  set(ENV{AMENT_PREFIX_PATH} "${_snce_ament_prefix}")
  message(STATUS "snce_nav_msgs: AMENT_PREFIX_PATH unset, using ${_snce_ament_prefix}")
endif()

find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AgentState.msg"
  "msg/CrowdState.msg"
  "msg/EpisodeStatus.msg"
  "srv/ResetEpisode.srv"
  DEPENDENCIES std_msgs geometry_msgs
)

# pip wheels (work-around 2): the wheels' exported targets name include folders of the machine that built
# them (/opt/python/... for the Python and NumPy headers). CMake refuses imported targets whose include
# folders do not exist, so drop those entries; this project's own Python and NumPy headers are added by
# rosidl_generator_py from find_package(Python3 ... NumPy).
get_directory_property(_snce_imported IMPORTED_TARGETS)
foreach(_target IN LISTS _snce_imported)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _dirs)
    continue()
  endif()
  set(_kept "")
  set(_dropped FALSE)
  foreach(_dir IN LISTS _dirs)
    if(NOT _dir MATCHES "\\$<" AND NOT EXISTS "${_dir}")
      set(_dropped TRUE)
    else()
      list(APPEND _kept "${_dir}")
    endif()
  endforeach()
  if(_dropped)
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()

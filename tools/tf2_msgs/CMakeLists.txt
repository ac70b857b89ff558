# tf2_msgs for a pip-wheel ROS 2: messages only (the FrameGraph service and the LookupTransform
# action are left out: nothing here uses them, and the action would pull action_msgs' generators).
cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

# The pip wheels' exported Python targets name the include directory of the machine that built
# them (/opt/python/...); drop every include directory that does not exist here.
foreach(dep builtin_interfaces geometry_msgs std_msgs)
  foreach(suffix rosidl_generator_py rosidl_generator_c rosidl_typesupport_c
                 rosidl_typesupport_fastrtps_c rosidl_typesupport_introspection_c)
    set(target ${dep}::${dep}__${suffix})
    if(TARGET ${target})
      get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
      if(dirs)
        set(kept "")
        foreach(dir ${dirs})
          if(EXISTS "${dir}" OR dir MATCHES "^\\$<")
            list(APPEND kept "${dir}")
          endif()
        endforeach()
        set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${kept}")
      endif()
    endif()
  endforeach()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

<!-- The irld_ros estimator: ros2 launch irld_ros estimator.launch.xml (same arguments as estimator.launch.py). -->
<launch>
  <arg name="namespace" default="" description="namespace of the node (one per person)"/>
  <arg name="node_name" default="estimator" description="name of the node"/>
  <arg name="map_file" default="" description="map YAML file or built-in map name; empty: map and goal topics"/>
  <arg name="params_file" default="$(find-pkg-share irld_ros)/config/estimator.yaml" description="ros__parameters YAML file"/>
  <arg name="use_sim_time" default="false" description="use /clock as the node's time"/>
  <arg name="lifecycle" default="false" description="start the lifecycle (managed) variant"/>
  <arg name="log_level" default="info" description="logger level of the node"/>
  <arg name="fastdds_profile" default="$(find-pkg-share irld_ros)/config/fastdds_estimator.xml" description="Fast DDS XML profile of the node's participant (its lease)"/>
  <node pkg="irld_ros" exec="estimator" name="$(var node_name)" namespace="$(var namespace)" output="screen"
        ros_args="--log-level $(var log_level)" unless="$(var lifecycle)">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
    <param name="map_file" value="$(var map_file)" type="str"/>
    <env name="FASTRTPS_DEFAULT_PROFILES_FILE" value="$(var fastdds_profile)"/>
    <env name="FASTDDS_DEFAULT_PROFILES_FILE" value="$(var fastdds_profile)"/>
  </node>
  <node pkg="irld_ros" exec="estimator" name="$(var node_name)" namespace="$(var namespace)" output="screen"
        args="--lifecycle" ros_args="--log-level $(var log_level)" if="$(var lifecycle)">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
    <param name="map_file" value="$(var map_file)" type="str"/>
    <env name="FASTRTPS_DEFAULT_PROFILES_FILE" value="$(var fastdds_profile)"/>
    <env name="FASTDDS_DEFAULT_PROFILES_FILE" value="$(var fastdds_profile)"/>
  </node>
</launch>

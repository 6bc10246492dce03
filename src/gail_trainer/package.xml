<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>gail_trainer</name>
  <version>0.1.0</version>
  <description>Offline trainers: the A-CRL expert (SAC) and its GAIL distillation, and the evaluation.</description>
  <maintainer email="acrl@example.com">acrl developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>acrl_sim</exec_depend>
  <exec_depend>acrl_policy</exec_depend>
  <exec_depend>dual_updater</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>rclpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<package format="2">
  <name>focus_drake</name>
  <version>0.1.0</version>
  <description>Robot, rope and scene models of focus-drake (URIs package://focus_drake/...).</description>
  <maintainer email="focus-drake@example.org">focus-drake developers</maintainer>
  <license>BSD-3-Clause</license>
</package>

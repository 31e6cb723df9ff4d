# imupose sensor map: Xsens MVN segment / sensor labels -> limb (parent joint, child joint)
# of the skeleton. MVN's sensors carry the label of the segment they sit on, so this map
# serves both `orientation` (segments) and `sensorOrientation` (sensors) of an .mvnx file.
# The other MVN sensors (Pelvis, T8, Head, shoulders, hands, feet) are on no IMU limb of
# totalcapture16 and are not used.
skeleton: totalcapture16
sensors:
  RightUpperLeg: [rhip, rknee]
  RightLowerLeg: [rknee, rankle]
  LeftUpperLeg: [lhip, lknee]
  LeftLowerLeg: [lknee, lankle]
  LeftUpperArm: [lshoulder, lelbow]
  LeftForeArm: [lelbow, lwrist]
  RightUpperArm: [rshoulder, relbow]
  RightForeArm: [relbow, rwrist]

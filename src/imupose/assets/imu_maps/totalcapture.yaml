# imupose sensor map: Total Capture's Xsens sensor names -> limb (parent joint, child joint)
# of the skeleton (imupose.datasets.totalcapture.names.SENSOR_OF_LIMB). Head, Sternum,
# Pelvis and the feet are on no IMU limb of totalcapture16 and are not used.
skeleton: totalcapture16
sensors:
  R_UpLeg: [rhip, rknee]
  R_LowLeg: [rknee, rankle]
  L_UpLeg: [lhip, lknee]
  L_LowLeg: [lknee, lankle]
  L_UpArm: [lshoulder, lelbow]
  L_LowArm: [lelbow, lwrist]
  R_UpArm: [rshoulder, relbow]
  R_LowArm: [relbow, rwrist]

# innon's humanoid with parallel grippers: a gripper embodiment by config alone (fingertip slots invalid,
# gripper distance valid). Landmark frames are fixed marker links on the palm.
name: innon_humanoid_gripper
description:
  path: innon_humanoid/innon_humanoid_gripper.urdf
  builtin: true
base_link: pelvis
# the virtual head frame: the camera link (pitched 35 deg in the URDF) pitched 15 deg further, so
# the head looks 50 deg down at the table like people handling things (EgoDex heads pitch down
# steeply); the robot has no neck joints, so the pitch is fixed (innon.evaluation plans human
# heads with the same mean pitch, docs/EVALUATION.md)
head:
  link: head_camera
  offset: {rpy: [0.0, 0.2618, 0.0]}
hands:
  left:
    wrist_link: left_wrist_link
    mcp: {index: left_index_mark, middle: left_middle_mark, little: left_little_mark}
    gripper: {joint: left_gripper_joint, position: [0.0, 0.04], distance: [0.0, 0.08]}
  right:
    wrist_link: right_wrist_link
    mcp: {index: right_index_mark, middle: right_middle_mark, little: right_little_mark}
    gripper: {joint: right_gripper_joint, position: [0.0, 0.04], distance: [0.0, 0.08]}
groups:
  left_arm: [left_shoulder_pitch_joint, left_shoulder_roll_joint, left_shoulder_yaw_joint, left_elbow_joint,
             left_wrist_yaw_joint, left_wrist_pitch_joint, left_wrist_roll_joint]
  right_arm: [right_shoulder_pitch_joint, right_shoulder_roll_joint, right_shoulder_yaw_joint, right_elbow_joint,
              right_wrist_yaw_joint, right_wrist_pitch_joint, right_wrist_roll_joint]
  left_hand: [left_gripper_joint, left_gripper_mimic_joint]
  right_hand: [right_gripper_joint, right_gripper_mimic_joint]
nominal:
  left_shoulder_pitch_joint: -0.6
  right_shoulder_pitch_joint: -0.6
  left_elbow_joint: 1.0
  right_elbow_joint: 1.0

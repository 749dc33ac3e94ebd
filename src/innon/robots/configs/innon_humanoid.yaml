# innon's own simple upper-body humanoid (primitive shapes), shipped in the package.
name: innon_humanoid
description:
  path: innon_humanoid/innon_humanoid.urdf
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
    mcp: {index: left_index_proximal, middle: left_middle_proximal, little: left_little_proximal}
    fingertips:
      thumb: left_thumb_tip
      index: left_index_tip
      middle: left_middle_tip
      ring: left_ring_tip
      little: left_little_tip
    scale: {thumb: 1.37, index: 1.08, middle: 1.05, ring: 1.05, little: 1.1}
  right:
    wrist_link: right_wrist_link
    mcp: {index: right_index_proximal, middle: right_middle_proximal, little: right_little_proximal}
    fingertips:
      thumb: right_thumb_tip
      index: right_index_tip
      middle: right_middle_tip
      ring: right_ring_tip
      little: right_little_tip
    scale: {thumb: 1.37, index: 1.08, middle: 1.05, ring: 1.05, little: 1.1}
groups:
  left_arm: [left_shoulder_pitch_joint, left_shoulder_roll_joint, left_shoulder_yaw_joint, left_elbow_joint,
             left_wrist_yaw_joint, left_wrist_pitch_joint, left_wrist_roll_joint]
  right_arm: [right_shoulder_pitch_joint, right_shoulder_roll_joint, right_shoulder_yaw_joint, right_elbow_joint,
              right_wrist_yaw_joint, right_wrist_pitch_joint, right_wrist_roll_joint]
  left_hand: [left_index_proximal_joint, left_index_distal_joint, left_middle_proximal_joint, left_middle_distal_joint,
              left_ring_proximal_joint, left_ring_distal_joint, left_little_proximal_joint, left_little_distal_joint,
              left_thumb_yaw_joint, left_thumb_pitch_joint, left_thumb_distal_joint]
  right_hand: [right_index_proximal_joint, right_index_distal_joint, right_middle_proximal_joint, right_middle_distal_joint,
               right_ring_proximal_joint, right_ring_distal_joint, right_little_proximal_joint, right_little_distal_joint,
               right_thumb_yaw_joint, right_thumb_pitch_joint, right_thumb_distal_joint]
# arms forward with the elbows bent, hands in front of the body (the posture regulariser's target)
nominal:
  left_shoulder_pitch_joint: -0.6
  right_shoulder_pitch_joint: -0.6
  left_elbow_joint: 1.0
  right_elbow_joint: 1.0

# Unitree G1 (29 DoF) with Inspire DFQ hands. Description: unitreerobotics/unitree_ros (BSD-3-Clause), not copied.
name: g1_inspire
description:
  path: unitree_g1/g1_29dof_rev_1_0_with_inspire_hand_DFQ.urdf
  repository: https://github.com/unitreerobotics/unitree_ros
  repository_path: robots/g1_description/g1_29dof_rev_1_0_with_inspire_hand_DFQ.urdf
  url: https://raw.githubusercontent.com/unitreerobotics/unitree_ros/master/robots/g1_description/g1_29dof_rev_1_0_with_inspire_hand_DFQ.urdf
# human motion (source="human"): wrists shoulder to shoulder, scaled by arm length (docs/ROBOTS.md)
workspace: {reach: 0.7}
base_link: pelvis
# the head camera (RealSense D435) frame: x along the optical axis, pitched down ~48 deg
head:
  link: d435_link
hands:
  left:
    wrist_link: left_wrist_yaw_link
    mcp: {index: L_index_proximal, middle: L_middle_proximal, little: L_pinky_proximal}
    # the DFQ hand has no tip links: tip points in the distal links (the same Inspire geometry as
    # the tip joints of the H1 Inspire description)
    fingertips:
      thumb: {link: L_thumb_distal, offset: [0.015, -0.013, -0.004]}
      index: {link: L_index_intermediate, offset: [-0.005, -0.04, -0.004]}
      middle: {link: L_middle_intermediate, offset: [-0.005, -0.045, -0.004]}
      ring: {link: L_ring_intermediate, offset: [-0.002, -0.04, -0.004]}
      little: {link: L_pinky_intermediate, offset: [-0.002, -0.032, -0.004]}
    scale: {thumb: 1.85, index: 1.55, middle: 1.49, ring: 1.55, little: 1.7}
  right:
    wrist_link: right_wrist_yaw_link
    mcp: {index: R_index_proximal, middle: R_middle_proximal, little: R_pinky_proximal}
    fingertips:
      thumb: {link: R_thumb_distal, offset: [0.015, 0.013, -0.004]}
      index: {link: R_index_intermediate, offset: [-0.005, 0.04, -0.004]}
      middle: {link: R_middle_intermediate, offset: [-0.005, 0.045, -0.004]}
      ring: {link: R_ring_intermediate, offset: [-0.002, 0.04, -0.004]}
      little: {link: R_pinky_intermediate, offset: [-0.002, 0.032, -0.004]}
    scale: {thumb: 1.85, index: 1.55, middle: 1.49, ring: 1.55, little: 1.7}
groups:
  left_arm: [left_shoulder_pitch_joint, left_shoulder_roll_joint, left_shoulder_yaw_joint, left_elbow_joint,
             left_wrist_roll_joint, left_wrist_pitch_joint, left_wrist_yaw_joint]
  right_arm: [right_shoulder_pitch_joint, right_shoulder_roll_joint, right_shoulder_yaw_joint, right_elbow_joint,
              right_wrist_roll_joint, right_wrist_pitch_joint, right_wrist_yaw_joint]
  left_hand: [L_index_proximal_joint, L_index_intermediate_joint, L_middle_proximal_joint, L_middle_intermediate_joint,
              L_pinky_proximal_joint, L_pinky_intermediate_joint, L_ring_proximal_joint, L_ring_intermediate_joint,
              L_thumb_proximal_yaw_joint, L_thumb_proximal_pitch_joint, L_thumb_intermediate_joint, L_thumb_distal_joint]
  right_hand: [R_index_proximal_joint, R_index_intermediate_joint, R_middle_proximal_joint, R_middle_intermediate_joint,
               R_pinky_proximal_joint, R_pinky_intermediate_joint, R_ring_proximal_joint, R_ring_intermediate_joint,
               R_thumb_proximal_yaw_joint, R_thumb_proximal_pitch_joint, R_thumb_intermediate_joint, R_thumb_distal_joint]
nominal:
  left_shoulder_pitch_joint: -0.3
  right_shoulder_pitch_joint: -0.3
  left_elbow_joint: 1.0
  right_elbow_joint: 1.0

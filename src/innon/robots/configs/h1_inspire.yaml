# Unitree H1 with 7-DoF arms and Inspire hands (the PH2D robot). Description: RogerQi/human-policy (MIT), not copied.
name: h1_inspire
description:
  path: h1_inspire_hat/urdf/h1_inspire.urdf
  repository: https://github.com/RogerQi/human-policy
  repository_path: assets/h1_inspire_sim/urdf/h1_inspire.urdf
  url: https://raw.githubusercontent.com/RogerQi/human-policy/main/assets/h1_inspire_sim/urdf/h1_inspire.urdf
# human motion (source="human"): wrists shoulder to shoulder, scaled by arm length (docs/ROBOTS.md)
# H1's wrists (pitch -0.47..0.35 rad) cannot follow human wrist orientations: centred by a fixed rotation
workspace: {reach: 0.8, rotation: [-0.15, 0.0, 0.2]}
base_link: pelvis
# H1 has no head link: a virtual head camera above the torso, pitched down 0.5 rad (assumed mount)
head:
  link: torso_link
  offset: {xyz: [0.1, 0.0, 0.62], rpy: [0.0, 0.5, 0.0]}
hands:
  left:
    wrist_link: left_wrist_yaw_link
    mcp: {index: L_index_proximal, middle: L_middle_proximal, little: L_pinky_proximal}
    fingertips: {thumb: L_thumb_tip, index: L_index_tip, middle: L_middle_tip, ring: L_ring_tip, little: L_pinky_tip}
    scale: {thumb: 1.85, index: 1.55, middle: 1.49, ring: 1.55, little: 1.7}
  right:
    wrist_link: right_wrist_yaw_link
    mcp: {index: R_index_proximal, middle: R_middle_proximal, little: R_pinky_proximal}
    fingertips: {thumb: R_thumb_tip, index: R_index_tip, middle: R_middle_tip, ring: R_ring_tip, little: R_pinky_tip}
    scale: {thumb: 1.85, index: 1.55, middle: 1.49, ring: 1.55, little: 1.7}
groups:
  left_arm: [left_shoulder_pitch_joint, left_shoulder_roll_joint, left_shoulder_yaw_joint, left_elbow_pitch_joint,
             left_elbow_roll_joint, left_wrist_pitch_joint, left_wrist_yaw_joint]
  right_arm: [right_shoulder_pitch_joint, right_shoulder_roll_joint, right_shoulder_yaw_joint, right_elbow_pitch_joint,
              right_elbow_roll_joint, right_wrist_pitch_joint, right_wrist_yaw_joint]
  left_hand: [L_index_proximal_joint, L_index_intermediate_joint, L_middle_proximal_joint, L_middle_intermediate_joint,
              L_pinky_proximal_joint, L_pinky_intermediate_joint, L_ring_proximal_joint, L_ring_intermediate_joint,
              L_thumb_proximal_yaw_joint, L_thumb_proximal_pitch_joint, L_thumb_intermediate_joint, L_thumb_distal_joint]
  right_hand: [R_index_proximal_joint, R_index_intermediate_joint, R_middle_proximal_joint, R_middle_intermediate_joint,
               R_pinky_proximal_joint, R_pinky_intermediate_joint, R_ring_proximal_joint, R_ring_intermediate_joint,
               R_thumb_proximal_yaw_joint, R_thumb_proximal_pitch_joint, R_thumb_intermediate_joint, R_thumb_distal_joint]
nominal:
  left_shoulder_pitch_joint: -0.3
  right_shoulder_pitch_joint: -0.3
  left_elbow_pitch_joint: 1.0
  right_elbow_pitch_joint: 1.0
# PH2D's 26-d joint log (/obs/qpos, processed state[100:126]): per side 7 arm + 6 hand joints, left side
# first (assumed; see docs/ROBOTS.md). Hand values are normalised 0..1 (1 = open):
# q = (1 - x)(U - L) + L = U - (U - L) x, with L = [0,0,0,0,-0.1,0], U = [1.7,1.7,1.7,1.7,1.3,0.5]
# in the URDF order index, middle, pinky, ring, thumb yaw, thumb pitch.
joint_vectors:
  ph2d:
    - left_shoulder_pitch_joint
    - left_shoulder_roll_joint
    - left_shoulder_yaw_joint
    - left_elbow_pitch_joint
    - left_elbow_roll_joint
    - left_wrist_pitch_joint
    - left_wrist_yaw_joint
    - {joint: L_index_proximal_joint, scale: -1.7, offset: 1.7}
    - {joint: L_middle_proximal_joint, scale: -1.7, offset: 1.7}
    - {joint: L_pinky_proximal_joint, scale: -1.7, offset: 1.7}
    - {joint: L_ring_proximal_joint, scale: -1.7, offset: 1.7}
    - {joint: L_thumb_proximal_yaw_joint, scale: -1.4, offset: 1.3}
    - {joint: L_thumb_proximal_pitch_joint, scale: -0.5, offset: 0.5}
    - right_shoulder_pitch_joint
    - right_shoulder_roll_joint
    - right_shoulder_yaw_joint
    - right_elbow_pitch_joint
    - right_elbow_roll_joint
    - right_wrist_pitch_joint
    - right_wrist_yaw_joint
    - {joint: R_index_proximal_joint, scale: -1.7, offset: 1.7}
    - {joint: R_middle_proximal_joint, scale: -1.7, offset: 1.7}
    - {joint: R_pinky_proximal_joint, scale: -1.7, offset: 1.7}
    - {joint: R_ring_proximal_joint, scale: -1.7, offset: 1.7}
    - {joint: R_thumb_proximal_yaw_joint, scale: -1.4, offset: 1.3}
    - {joint: R_thumb_proximal_pitch_joint, scale: -0.5, offset: 0.5}

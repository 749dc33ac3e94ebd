# Fourier GR1-T1 with Fourier 6-DoF hands (the ActionNet robot). Description: FFTAI/Wiki-GRx-Models (GPL-3.0), not copied.
name: gr1t1_fourier
description:
  path: fourier_gr1t1/urdf/gr1t1_fourier_hand_6dof.urdf
  repository: https://github.com/FFTAI/Wiki-GRx-Models
  repository_path: GRX/GR1/gr1t1/urdf/gr1t1_fourier_hand_6dof.urdf
  url: https://raw.githubusercontent.com/FFTAI/Wiki-GRx-Models/master/GRX/GR1/gr1t1/urdf/gr1t1_fourier_hand_6dof.urdf
# human motion (source="human"): wrists shoulder to shoulder, scaled by arm length (docs/ROBOTS.md)
workspace: {reach: 0.6, rotation: [0.05, 0.0, 0.0], offset: [0.03, 0.0, 0.0]}
base_link: base_link
# the head camera: a virtual frame in front of the head's pitch link (head joints are held at the nominal pitch)
head:
  link: head_pitch_link
  offset: {xyz: [0.08, 0.0, 0.06]}
hands:
  left:
    wrist_link: left_hand_pitch_link
    mcp: {index: L_index_proximal_link, middle: L_middle_proximal_link, little: L_pinky_proximal_link}
    fingertips: {thumb: L_thumb_tip_link, index: L_index_tip_link, middle: L_middle_tip_link, ring: L_ring_tip_link,
                 little: L_pinky_tip_link}
    scale: {thumb: 1.38, index: 1.18, middle: 1.16, ring: 1.18, little: 1.31}
  right:
    wrist_link: right_hand_pitch_link
    mcp: {index: R_index_proximal_link, middle: R_middle_proximal_link, little: R_pinky_proximal_link}
    fingertips: {thumb: R_thumb_tip_link, index: R_index_tip_link, middle: R_middle_tip_link, ring: R_ring_tip_link,
                 little: R_pinky_tip_link}
    scale: {thumb: 1.38, index: 1.18, middle: 1.16, ring: 1.18, little: 1.31}
groups:
  left_arm: [left_shoulder_pitch_joint, left_shoulder_roll_joint, left_shoulder_yaw_joint, left_elbow_pitch_joint,
             left_wrist_yaw_joint, left_wrist_roll_joint, left_wrist_pitch_joint]
  right_arm: [right_shoulder_pitch_joint, right_shoulder_roll_joint, right_shoulder_yaw_joint, right_elbow_pitch_joint,
              right_wrist_yaw_joint, right_wrist_roll_joint, right_wrist_pitch_joint]
  left_hand: [L_index_proximal_joint, L_index_intermediate_joint, L_middle_proximal_joint, L_middle_intermediate_joint,
              L_pinky_proximal_joint, L_pinky_intermediate_joint, L_ring_proximal_joint, L_ring_intermediate_joint,
              L_thumb_proximal_yaw_joint, L_thumb_proximal_pitch_joint, L_thumb_distal_joint]
  right_hand: [R_index_proximal_joint, R_index_intermediate_joint, R_middle_proximal_joint, R_middle_intermediate_joint,
               R_pinky_proximal_joint, R_pinky_intermediate_joint, R_ring_proximal_joint, R_ring_intermediate_joint,
               R_thumb_proximal_yaw_joint, R_thumb_proximal_pitch_joint, R_thumb_distal_joint]
nominal:
  head_pitch_joint: 0.5
  left_shoulder_pitch_joint: -0.3
  right_shoulder_pitch_joint: -0.3
  left_elbow_pitch_joint: -1.0
  right_elbow_pitch_joint: -1.0
# Fourier ActionNet vectors (FORMATS.md): `robot` 32 joints, `hand` 12 (6-DoF hands; assumed radians).
joint_vectors:
  actionnet_robot: [left_hip_roll_joint, left_hip_yaw_joint, left_hip_pitch_joint, left_knee_pitch_joint,
                    left_ankle_pitch_joint, left_ankle_roll_joint, right_hip_roll_joint, right_hip_yaw_joint,
                    right_hip_pitch_joint, right_knee_pitch_joint, right_ankle_pitch_joint, right_ankle_roll_joint,
                    waist_yaw_joint, waist_pitch_joint, waist_roll_joint, head_yaw_joint, head_roll_joint,
                    head_pitch_joint, left_shoulder_pitch_joint, left_shoulder_roll_joint, left_shoulder_yaw_joint,
                    left_elbow_pitch_joint, left_wrist_yaw_joint, left_wrist_roll_joint, left_wrist_pitch_joint,
                    right_shoulder_pitch_joint, right_shoulder_roll_joint, right_shoulder_yaw_joint,
                    right_elbow_pitch_joint, right_wrist_yaw_joint, right_wrist_roll_joint, right_wrist_pitch_joint]
  actionnet_hand: [L_pinky_proximal_joint, L_ring_proximal_joint, L_middle_proximal_joint, L_index_proximal_joint,
                   L_thumb_proximal_pitch_joint, L_thumb_proximal_yaw_joint, R_pinky_proximal_joint,
                   R_ring_proximal_joint, R_middle_proximal_joint, R_index_proximal_joint,
                   R_thumb_proximal_pitch_joint, R_thumb_proximal_yaw_joint]

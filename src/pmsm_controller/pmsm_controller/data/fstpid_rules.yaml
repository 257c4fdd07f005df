# Default rule base of the fuzzy self-tuner (eq. 7 of the paper; the paper's own tables are in
# its reference [27], which is not available).
#
# Source: the classic fuzzy self-tuning PID tables for delta-Kp, delta-Ki, delta-Kd of
# J. Liu (Liu Jinkun), "Advanced PID Control and MATLAB Simulation", Publishing House of
# Electronics Industry, Beijing (2nd ed. 2004), section "fuzzy self-tuning PID"; the same
# tables are reproduced in many controller codes, e.g. rule_Kp/rule_Ki/rule_Kd of
# github.com/zcd1300/RM_Engineering_Zcd App/Fuzzy_Controller.h.
# Their labels NB NM NS ZO PS PM PB are relabelled in order to Z MS S M B MB VB
# (NB->Z, NM->MS, NS->S, ZO->M, PS->B, PM->MB, PB->VB), the paper's output labels (Fig. 15).
#
# Rows: set of the normalized error E (NB..PB, top to bottom); columns: set of the normalized
# error rate DE (NB..PB, left to right). Entry: output set.
#
# Universes: the multiplier K_o1 multiplies the optimal gain (K_p2 = K_p * K_p1, eq. 7).
# They are chosen so that at E = DE = 0 (ZE, ZE) the multiplier is exactly 1 and FSTOPID
# reduces to the optimal PID at the set point: kp1 and ki1 on [0, 2] (rule (ZE, ZE) -> M,
# centre 1), kd1 on [0, 3] (rule (ZE, ZE) -> S, centre 1).
source: >-
  J. Liu, Advanced PID Control and MATLAB Simulation, 2nd ed., PHEI, Beijing, 2004:
  fuzzy self-tuning PID tables for dKp, dKi, dKd (labels NB..PB relabelled in order to Z..VB)
input_labels: [NB, NM, NS, ZE, PS, PM, PB]
output_labels: [Z, MS, S, M, B, MB, VB]
universe:
  kp1: [0.0, 2.0]
  ki1: [0.0, 2.0]
  kd1: [0.0, 3.0]
rules:
  kp1:
    - [VB, VB, MB, MB, B,  M,  M ]
    - [VB, VB, MB, B,  B,  M,  S ]
    - [MB, MB, MB, B,  M,  S,  S ]
    - [MB, MB, B,  M,  S,  MS, MS]
    - [B,  B,  M,  S,  S,  MS, MS]
    - [B,  M,  S,  MS, MS, MS, Z ]
    - [M,  M,  MS, MS, MS, Z,  Z ]
  ki1:
    - [Z,  Z,  MS, MS, S,  M,  M ]
    - [Z,  Z,  MS, S,  S,  M,  M ]
    - [Z,  MS, S,  S,  M,  B,  B ]
    - [MS, MS, S,  M,  B,  MB, MB]
    - [MS, S,  M,  B,  B,  MB, VB]
    - [M,  M,  B,  B,  MB, VB, VB]
    - [M,  M,  B,  MB, MB, VB, VB]
  kd1:
    - [B,  S,  Z,  Z,  Z,  MS, B ]
    - [B,  S,  Z,  MS, MS, S,  M ]
    - [M,  S,  MS, MS, S,  S,  M ]
    - [M,  S,  S,  S,  S,  S,  M ]
    - [M,  M,  M,  M,  M,  M,  M ]
    - [VB, S,  B,  B,  B,  B,  VB]
    - [VB, MB, MB, MB, B,  B,  VB]

# Mixed steps (pam-actuator demo --scenario scenarios/mixed_steps.yaml): steps of 5-40° at stiffness
# 14-26 N·m/rad with a 0.3 kg payload part-way; written 2026-12-23 to judge a control change on
# steps it was not tuned on. Times in s, angles in degrees, stiffness in N·m/rad, payload in kg.
description: steps of 5-40 deg at stiffness 14-26, with a payload part-way
duration: 22.0
events:
  - {t: 0.0, angle_deg: 0.0, stiffness: 18.0, method: stiffness}
  - {t: 1.0, angle_deg: 15.0}
  - {t: 3.5, angle_deg: 10.0, stiffness: 14.0}
  - {t: 6.0, angle_deg: -25.0}
  - {t: 9.0, angle_deg: 15.0, stiffness: 26.0}
  - {t: 12.0, payload_kg: 0.3}
  - {t: 13.0, angle_deg: -5.0}
  - {t: 15.5, angle_deg: 35.0}
  - {t: 18.5, angle_deg: 0.0, stiffness: 22.0}

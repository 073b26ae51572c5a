# Small steps (pam-actuator demo --scenario scenarios/small_steps.yaml): 1°, 2°, 5° and 10° steps,
# each up and down, on both sides of 0°, 1.5 s holds at a constant 20 N·m/rad. Times in s, angles
# in degrees, stiffness in N·m/rad. Shows the friction dead band and the limit cycle at small errors.
description: small steps of 1, 2, 5 and 10 degrees in both directions, 1.5 s holds, stiffness 20
duration: 25.0
events:
  - {t: 0.0, angle_deg: 0.0, stiffness: 20.0, method: stiffness}
  - {t: 1.0, angle_deg: 1.0}
  - {t: 2.5, angle_deg: 0.0}
  - {t: 4.0, angle_deg: 2.0}
  - {t: 5.5, angle_deg: 0.0}
  - {t: 7.0, angle_deg: 5.0}
  - {t: 8.5, angle_deg: 0.0}
  - {t: 10.0, angle_deg: 10.0}
  - {t: 11.5, angle_deg: 0.0}
  - {t: 13.0, angle_deg: -1.0}
  - {t: 14.5, angle_deg: 0.0}
  - {t: 16.0, angle_deg: -2.0}
  - {t: 17.5, angle_deg: 0.0}
  - {t: 19.0, angle_deg: -5.0}
  - {t: 20.5, angle_deg: 0.0}
  - {t: 22.0, angle_deg: -10.0}
  - {t: 23.5, angle_deg: 0.0}

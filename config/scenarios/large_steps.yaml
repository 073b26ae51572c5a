# Large steps (pam-actuator demo --scenario scenarios/large_steps.yaml): steps of up to 55°
# (-25° -> 30°) with 1.5 s holds; the stiffness changes to 12 and later to 28 N·m/rad during holds,
# the payload to 0 and later to 0.5 kg. Times in s, angles in degrees, stiffness in N·m/rad,
# payload in kg. Every segment is within the rig's stiffness range (metrics: feasible): 12 N·m/rad
# is reachable up to ±25°, 28 N·m/rad only up to about ±10°, so the steps shrink after each change.
description: large steps up to 55 degrees, stiffness changes to 12 and 28, payload 0 and 0.5 kg
duration: 23.5
events:
  - {t: 0.0, angle_deg: 0.0, stiffness: 20.0, method: stiffness}
  - {t: 1.0, angle_deg: 30.0}
  - {t: 2.5, angle_deg: -25.0}
  - {t: 4.0, angle_deg: 30.0}
  - {t: 5.5, angle_deg: -20.0}
  - {t: 7.0, stiffness: 12.0}
  - {t: 8.5, angle_deg: 25.0}
  - {t: 10.0, angle_deg: -25.0}
  - {t: 11.5, payload_kg: 0.0}
  - {t: 13.0, angle_deg: 25.0}
  - {t: 14.5, angle_deg: 0.0}
  - {t: 16.0, stiffness: 28.0}
  - {t: 17.5, angle_deg: 10.0}
  - {t: 19.0, angle_deg: -10.0}
  - {t: 20.5, payload_kg: 0.5}
  - {t: 22.0, angle_deg: 0.0}

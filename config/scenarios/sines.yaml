# Sines (pam-actuator demo --scenario scenarios/sines.yaml): ±12° at 0.8 Hz and at 1.0 Hz, ±8° at
# 0.3 Hz around 10°, ±20° at 0.5 Hz, each 4-5 s (whole periods or half periods, so each ends on its
# offset), separated by holds in which the stiffness changes (12-28 N·m/rad). Times in s, angles in
# degrees, stiffness in N·m/rad. Every segment is within the rig's stiffness range (metrics: feasible).
description: sines at 0.3-1.0 Hz and 8-20 degrees, stiffness 12-28, separated by holds
duration: 25.0
events:
  - {t: 0.0, angle_deg: 0.0, stiffness: 20.0, method: stiffness}
  - {t: 1.0, sine: {amplitude_deg: 12.0, frequency_hz: 0.8, offset_deg: 0.0, duration: 5.0}}
  - {t: 6.0, stiffness: 28.0}
  - {t: 7.5, stiffness: 24.0, sine: {amplitude_deg: 12.0, frequency_hz: 1.0, offset_deg: 0.0, duration: 4.0}}
  - {t: 11.5, angle_deg: 10.0, stiffness: 12.0}
  - {t: 13.0, sine: {amplitude_deg: 8.0, frequency_hz: 0.3, offset_deg: 10.0, duration: 5.0}}
  - {t: 18.0, angle_deg: 0.0, stiffness: 16.0}
  - {t: 19.5, sine: {amplitude_deg: 20.0, frequency_hz: 0.5, offset_deg: 0.0, duration: 4.0}}
  - {t: 23.5, stiffness: 20.0}

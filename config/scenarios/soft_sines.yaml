# Soft sines (pam-actuator demo --scenario scenarios/soft_sines.yaml): steps and sines at low and high
# stiffness (13-25 N·m/rad), ±10-15° at 0.4-0.7 Hz around offsets; written 2026-12-23 like
# mixed_steps.yaml. Times in s, angles in degrees, stiffness in N·m/rad.
description: low-stiffness steps and sines at 0.4-0.7 Hz around offsets
duration: 20.0
events:
  - {t: 0.0, angle_deg: -10.0, stiffness: 13.0, method: stiffness}
  - {t: 1.0, angle_deg: 8.0}
  - {t: 3.5, sine: {amplitude_deg: 15.0, frequency_hz: 0.7, offset_deg: 8.0, duration: 4.2857}}
  - {t: 8.0, angle_deg: 20.0, stiffness: 25.0}
  - {t: 10.5, sine: {amplitude_deg: 10.0, frequency_hz: 0.4, offset_deg: 20.0, duration: 5.0}}
  - {t: 16.0, angle_deg: -15.0, stiffness: 17.0}

# Default demo scenario (pam-actuator demo). Times in s, angles in degrees, stiffness in N·m/rad,
# payload in kg. Every event starts a segment; format: docs/demo.md.
description: steps, a sine, stiffness change at constant angle, payload change
duration: 20.0
events:
  - {t: 0.0, angle_deg: 0.0, stiffness: 20.0, method: stiffness}
  - {t: 1.0, angle_deg: 30.0}
  - {t: 5.0, angle_deg: -20.0}
  - {t: 8.0, angle_deg: 0.0}
  - {t: 9.0, sine: {amplitude_deg: 20.0, frequency_hz: 0.5, offset_deg: 0.0, duration: 6.0}}
  - {t: 16.0, stiffness: 28.0}
  - {t: 18.0, payload_kg: 0.5}

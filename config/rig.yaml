# Rig geometry, limits and load of the rotary PAM actuator (SI units).
# Provenance: paper = Balara & Tóthová 2016 (MM Science Journal); the lost digits make some
# values estimates, marked as such.
rig:
  rest_length_m: 0.30          # estimate: not recovered from the paper; matches the DMSP-20-300 data
  pulley_radius_m: 0.03        # estimate: not recovered (paper: a value of digits 0-5)
  setup_contraction: 0.125     # paper (medium): set-up at κ_max/2, Δκ = ±12.5 % around it
  max_contraction: 0.25        # paper (high): κ_max = 25 % of l0
  max_pressure_pa: 600000.0    # paper (high): p_max = 600 kPa gauge
  atmospheric_pressure_pa: 101325.0  # topics carry absolute pressure; the model uses gauge
  max_angle_rad: 0.6109        # ±35°: targets beyond are rejected, the last valid one kept (stroke is ±71.6°)
load:
  arm_length_m: 0.25           # feasibility study: 0.2 kg at 0.25 m, arm hanging down at φ = 0
  payload_kg: 0.2
  arm_mass_kg: 0.1             # estimate
  arm_com_m: 0.125             # estimate: arm's centre of mass from the shaft
  arm_inertia_kgm2: 0.003      # estimate: arm, pulley and shaft about the axis, without payload
  gravity_m_s2: 9.81

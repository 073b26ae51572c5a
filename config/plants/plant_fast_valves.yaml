# Plant variant "fast valves": a rig with larger, quicker valves, short tubing and a low-friction
# bearing. Differs from ../plant.yaml in: valve conductances +25 %, critical ratio b 0.4, dead
# volume 5 cm3, friction x0.5 (the switching delay stays at 3 ms). Why: to check that the
# controller tuned on the default plant does not overshoot or limit-cycle when the air flows
# faster and the arm is less damped (pam-actuator demo --plant-file plants/plant_fast_valves.yaml).
plant:
  physics_rate_hz: 2000.0        # fixed integration step 1/rate; >= 2 kHz
  pneumatic_substeps: 1          # pressure sub-steps per physics step (raise for large conductances)
  seed: 0                        # sensor noise seed (the physics itself is deterministic)
  valves:
    inlet_conductance_m3_s_pa: 0.5e-8    # default 0.4e-8 +25 %: C = 0.5 dm3/(s bar)
    outlet_conductance_m3_s_pa: 0.5e-8   # default 0.4e-8 +25 %
    critical_pressure_ratio: 0.4         # ISO 6358 b; default 0.3 (a less restrictive valve body)
    switching_delay_s: 0.003             # as the default: fast 2/2 valves respond in 1-5 ms
  pneumatics:
    supply_pressure_pa: 600000.0         # gauge; paper notes 600-700 kPa
    polytropic_index: 1.2                # between isothermal (1) and adiabatic (1.4)
    supply_temperature_k: 293.15
    rest_volume_per_length_m2: 3.2e-4    # 80 cm3 at rest for l0 = 0.25 m (20 mm bore), scaled by l0
    braid_angle_rest_deg: 30.0           # McKibben braid angle at rest: V(25 %) ~ 1.7 x V(rest)
    dead_volume_m3: 5.0e-6               # default 10 cm3: short tubes, valves on the muscle (low end of 5-15 cm3)
  mechanics:
    viscous_friction_nms_rad: 0.05       # default 0.1 x0.5: a smoother bearing, less damping
    coulomb_friction_nm: 0.025           # default 0.05 x0.5: dead band ~0.07 deg at K = 20 N m/rad
    stiction_velocity_rad_s: 0.001       # Karnopp band: below it the arm sticks unless |torque| > Coulomb
  sensors:
    pressure_noise_pa: 1000.0            # transducer noise, 1 sigma
    pressure_full_scale_pa: 1000000.0    # transducer 0...1000 kPa gauge <-> ADC 0...pressure_adc_counts
    pressure_adc_counts: 32767
    encoder_counts_per_rev: 4096
    encoder_zero_offset_counts: 0        # counts reported at phi = 0

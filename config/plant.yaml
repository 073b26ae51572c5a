# Simulated plant: valves, pneumatics, mechanics, sensors (SI units; pressures gauge unless named _abs).
# Provenance: the source paper (Balara and Tóthová 2016, README "Source") for the valves and pneumatics, estimates elsewhere.
plant:
  physics_rate_hz: 2000.0        # fixed integration step 1/rate; >= 2 kHz
  pneumatic_substeps: 1          # pressure sub-steps per physics step (raise for large conductances)
  seed: 0                        # sensor noise seed (the physics itself is deterministic)
  valves:
    inlet_conductance_m3_s_pa: 0.4e-8    # ISO 6358 C = 0.4 dm3/(s bar) (paper notes: sound default)
    outlet_conductance_m3_s_pa: 0.4e-8
    critical_pressure_ratio: 0.3         # ISO 6358 b
    switching_delay_s: 0.003             # fast 2/2 valves respond in 1-5 ms
  pneumatics:
    supply_pressure_pa: 600000.0         # gauge; paper notes 600-700 kPa
    polytropic_index: 1.2                # between isothermal (1) and adiabatic (1.4)
    supply_temperature_k: 293.15
    rest_volume_per_length_m2: 3.2e-4    # 80 cm3 at rest for l0 = 0.25 m (20 mm bore), scaled by l0
    braid_angle_rest_deg: 30.0           # McKibben braid angle at rest: V(25 %) ~ 1.7 x V(rest)
    dead_volume_m3: 10.0e-6              # fittings and tube, 5-15 cm3
  mechanics:
    viscous_friction_nms_rad: 0.1        # estimate
    coulomb_friction_nm: 0.05            # estimate: a dead band of ~0.15 deg at K = 20 N m/rad
    stiction_velocity_rad_s: 0.001       # Karnopp band: below it the arm sticks unless |torque| > Coulomb
  sensors:
    pressure_noise_pa: 1000.0            # transducer noise, 1 sigma
    pressure_full_scale_pa: 1000000.0    # transducer 0...1000 kPa gauge <-> ADC 0...pressure_adc_counts
    pressure_adc_counts: 32767
    encoder_counts_per_rev: 4096
    encoder_zero_offset_counts: 0        # counts reported at phi = 0

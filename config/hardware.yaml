# Parameters of the node graph on the real rig (pam-actuator bringup --hardware): SocketCAN can0.
# Bring the interface up first: sudo ip link set can0 up type can bitrate 500000
/**:
  ros__parameters:
    muscle_file: muscle_mas20.yaml    # re-calibrate for your muscles: docs/identification.md
    rig_file: rig.yaml
    can.interface: socketcan
    can.channel: can0
    can.bitrate: 500000
    can.io_node_id: 16                # 0x10, CiA 401 I/O module
    can.encoder_node_id: 32           # 0x20, CiA 406 encoder
    # sensor scaling: sensor_bridge and the valve driver's pressure loop both decode the PDOs
    pressure.full_scale: 1000000.0    # transducer: 0…1000 kPa gauge <-> 0…32767
    encoder.counts_per_rev: 4096
    encoder.zero_offset: 0            # counts at the set-up position (both muscles equal)

/**/valve_driver:
  ros__parameters:
    mode: pressure                    # the pressure loop runs here; `direct` for valve checks
    command_timeout: 0.1
    io_consumer_time: 0.1
    max_open_time: 0.012              # no pressure sample for this long -> all valves closed [s]
    # The pressure loop predicts with these valve and volume values (defaults = the default
    # simulated plant: estimates). Measure your rig's and put them here: valve.inlet_conductance,
    # valve.outlet_conductance, valve.critical_pressure_ratio, valve.switching_delay,
    # pneumatics.supply_pressure, pneumatics.dead_volume (README, "Connecting real hardware"; docs/identification.md).

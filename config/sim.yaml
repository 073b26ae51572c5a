# Parameters of the whole node graph against the simulated plant (pam-actuator bringup --sim / demo).
# Every node's parameters, with types, units and ranges, are listed in docs/reference.md; only what
# differs from the defaults, or what several nodes must agree on, is set here.
/**:
  ros__parameters:
    muscle_file: muscle_mas20.yaml    # written by `pam-actuator calibrate`
    rig_file: rig.yaml                # geometry, limits, arm and payload
    # One CAN bus shared by the processes through python-can-remote on 127.0.0.1. `bringup` and
    # `demo` start the server on a free port and override can.channel; with SocketCAN vcan0 use
    # can.interface: socketcan, can.channel: vcan0.
    can.interface: remote
    can.channel: ws://127.0.0.1:54701/

/**/simulated_plant:
  ros__parameters:
    plant_file: plant.yaml            # valves, volumes, supply, friction, sensor noise
    seed: 1                           # deterministic sensor noise
    publish_rate: 100.0               # sim/ ground-truth topics [Hz] (valve outputs also on every change)
    update_rate: 250.0                # the plant's timer [Hz]: each of its runs delays the valve driver's commands in the composed process

/**/sensor_bridge:
  ros__parameters:
    decimation: 2                     # topics at 250 Hz: the pressure loop reads the PDOs itself (docs/performance.md)

/**/valve_driver:
  ros__parameters:
    mode: pressure                    # the pressure loop runs here, on each pressure PDO
    command_timeout: 0.1              # no fresh pressure command for this long -> all valves closed [s]
    io_consumer_time: 0.1             # I/O module closes all valves this long after our heartbeat stops [s]
    max_open_time: 0.012              # a stalled stream of pressure samples lets valves stay open at most this long [s]
    watchdog_period: 0.01             # checks the timeouts this often [s]

/**/position_controller:
  ros__parameters:
    feedforward.enabled: true
    max_sample_age: 0.030             # do not act on joint_states samples older than this [s]

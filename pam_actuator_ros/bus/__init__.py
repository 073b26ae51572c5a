"""The CAN side of the rig: codec (pure), bus opening, python-can-remote bridge, CANopen master
helpers and emulated devices. No rclpy here: the nodes in ``nodes/`` are thin adapters over it.

- ``codec``: valve bits, transducer and encoder scaling (pure functions, no I/O).
- ``interfaces``: the one place that opens a python-can bus (incl. the python-can-remote workaround).
- ``bridge``: start/stop a python-can-remote server on 127.0.0.1 for tests, bringup and demo.
- ``master``: the NMT master side (valve outputs, heartbeats, sensor PDO decoding) used by the nodes.
- ``emulated``: an emulated I/O module + encoder (canopen LocalNode from the same EDS files).
"""

# Parameters of the whole node graph against the simulated plant (placeholder; filled by the node issues)
/**:
  ros__parameters:
    muscle_file: muscle_mas20.yaml
    rig_file: rig.yaml

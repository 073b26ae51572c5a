"""sensor_bridge node (placeholder until its issue lands)."""
from ._placeholder import make_main

main = make_main("sensor_bridge")

if __name__ == "__main__":
    main()

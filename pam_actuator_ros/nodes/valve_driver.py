"""valve_driver node (placeholder until its issue lands)."""
from ._placeholder import make_main

main = make_main("valve_driver")

if __name__ == "__main__":
    main()

"""position_controller node (placeholder until its issue lands)."""
from ._placeholder import make_main

main = make_main("position_controller")

if __name__ == "__main__":
    main()

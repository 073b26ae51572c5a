"""stiffness_manager node (placeholder until its issue lands)."""
from ._placeholder import make_main

main = make_main("stiffness_manager")

if __name__ == "__main__":
    main()

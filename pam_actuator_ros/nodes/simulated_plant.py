"""simulated_plant node (placeholder until its issue lands)."""
from ._placeholder import make_main

main = make_main("simulated_plant")

if __name__ == "__main__":
    main()

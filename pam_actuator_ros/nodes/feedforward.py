"""feedforward node (placeholder until its issue lands)."""
from ._placeholder import make_main

main = make_main("feedforward")

if __name__ == "__main__":
    main()

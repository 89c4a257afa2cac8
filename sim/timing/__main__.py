"""``python -m sim.timing``: the timing engine's benchmark."""

from sim.timing import main

if __name__ == "__main__":
    main()

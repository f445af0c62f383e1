"""``python -m sitl.fake_px4``: the fake PX4 as a process (see :mod:`sitl.fake_px4.entry`)."""

from .entry import main

main()

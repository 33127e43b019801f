"""``python -m vjax.sim --out world.xml [--arm none|locked|actuated] [--no-panel]``: write the world's MJCF,
then ``python -m mujoco.viewer --mjcf=world.xml`` opens it (:func:`vjax.sim.mjcf.main`)."""

import sys

from vjax.sim.mjcf import main

if __name__ == "__main__":
    main()
    sys.exit(0)

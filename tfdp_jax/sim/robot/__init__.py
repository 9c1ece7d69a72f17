"""The robot every task shares: the FR3 arm and hand (``fr3``), its Cartesian controller
(``controller``) and the tabletop scene with the cameras (``scene``)."""

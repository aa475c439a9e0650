"""The path follower of Pitkänen et al. as pure functions and one stateful PathFollower.

Imports numpy, scipy and filterpy only: no CAN, no clocks, no files, no printing: everything
takes and returns values (path files are read by :mod:`diffbot_hw.pathfile`).

- :mod:`controller.path`: Bézier path, arc-length tables, run-time interpolation (III.A)
- :mod:`controller.spatial`: planar spatial algebra and dynamics (eqs. 1-7, 24)
- :mod:`controller.target`, :mod:`controller.accelerations`: eqs. 9-23
- :mod:`controller.allocation`, :mod:`controller.feasibility`: eqs. 25-31 (III.F-G)
- :mod:`controller.ukf`: environmental force estimate (III.H)
- :mod:`controller.ground`: wheel loads and the traction window (beyond the paper)
- :mod:`controller.speed_plan`: time-optimal speed profile v_max(s) (beyond the paper)
- :mod:`controller.follower`: steps 1-9 each cycle; :mod:`controller.params`: Table I
- :mod:`controller.pure_pursuit`: the baseline (regulated pure pursuit + wheel PI loops)
"""

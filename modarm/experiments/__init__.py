"""Experiments: measurements held against the model.

* :mod:`.recording` reads motion-capture recordings (the generic CSV, OptiTrack Motive
  CSV exports, C3D through ezc3d) and mapping files into one :class:`~.recording.Recording`;
* :mod:`.mocap` turns a recording into torsion and height per frame and per pressure
  level (paper §II-D, docs/conventions.md §9), each with its uncertainty from the marker noise
  (:mod:`.uncertainty`), estimating missing markers (:mod:`.estimate`), telling loading
  from unloading, and comparing with the model;
* :mod:`.calibrate` fits design parameters of the materials to measured points with one
  CasADi NLP (IPOPT);
* :mod:`.synthetic` makes recordings from the model itself, with their truth
  (``modarm mocap --synthetic``; the shipped ones in ``recordings/``, tests, benchmarks);
* :mod:`.live` live motion capture as a sensor source: Motive's NatNet stream or a
  recording replayed in real time (the same readers), as the ``markers`` sensors'
  readings a control loop takes (docs/live-mocap.md);
* :mod:`.paper` the paper's measured numbers, with their sources.

Units: mm, MPa, deg at every interface.
"""

"""Hardware in the loop: the bridge between the serial layer's sensor inputs and the
closed loop's sensors, on both sides of the port.

* :mod:`.wiring`: which controller input (``I0``, ``A1`` ...) each of an arm file's
  sensors is wired to;
* :mod:`.plant`: the simulated arm behind an emulated controller (``modarm emulate
  --plant ARM.yaml``): its valves drive the arm in real time, its inputs read the arm's
  sensors with their noise, bias and latency;
* :mod:`.host`: the host's side: a controller's readings turned into the control loop's
  readings (quaternion to rotation, counts to MPa, the controller's clock to run time).

See docs/hardware.md.
"""

"""Device drivers of the EXO-UL8 stack and their emulators.

* ATI Net F/T boxes over RDT/UDP: :mod:`.rdt` (codec), :mod:`.netft`
  (client), ``ft_sensor_node`` (parameters: :mod:`.ft_sensor_params`).
* CiA 402 joint drives over CANopen: :mod:`.cia402` (codec and state
  machine), ``joint_can_node`` (parameters: :mod:`.joint_can_params`).
* :mod:`.emulators` (:mod:`.netft_emulator`, :mod:`.cia402_emulator`): a
  Net F/T box and CiA 402 drives for tests and the simulation.
"""

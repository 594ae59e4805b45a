"""Device drivers: motor boards, range sensors, predecessor sensors.

This layer imports nothing else of ``platoon``: drivers talk to devices and
hand time-stamped measurements up through the interfaces in
:mod:`drivers.base` (one :class:`~drivers.base.Driver` life cycle, one
:class:`~drivers.base.DriverError` hierarchy). The agent picks an
implementation by the ``type`` field of the driver's section in the robot's
YAML, through :mod:`drivers.registry`; each driver names its config class.
"""

"""MAVLink input: a flight controller's IMU and GPS onto the bus (README.md).

``core`` maps decoded MAVLink messages onto ``imu`` and ``gps`` (pure);
``link`` is the pymavlink connection on its own thread; ``__main__`` is the
service shell between them and the bus.
"""

from services import require

require("mavlink")

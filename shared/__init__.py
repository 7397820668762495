"""Code shared by every service of the strapdown INS.

Conventions, stated once for the whole project (public contract:
``interface.md`` of the project, mirrored in README.md).

Units
    SI everywhere: s, m, m/s, m/s^2, rad, rad/s; magnetic field in uT.
    Degrees appear only at human edges (NMEA, config meant for people, the
    HMI) and always carry ``_deg`` in the name.

Frames
    ``n``  navigation frame, local NED (north, east, down) about a fixed
           geodetic origin published on ``ins/{vid}/nav/origin``.
    ``b``  body frame, FRD (x forward, y right, z down).
    ``e``  ECEF, WGS-84.
    Level and at rest the accelerometer reads specific force
    ``f_b = [0, 0, -g]`` with ``g = G0_M_S2``.

Names
    ``<quantity>_<frame>_<unit>``: ``gyr_b_rad_s``, ``vel_n_m_s``,
    ``mag_b_uT``, ``pos_n_m``.  ``C_nb`` and ``q_nb`` rotate body vectors
    into NED: ``v_n = C_nb @ v_b``.  ``*_std`` is 1 sigma, ``*_var`` a
    variance.

Rotations
    Quaternions are ``[w, x, y, z]``, Hamilton product, ``q_nb`` rotating
    body vectors into NED.  Euler angles are the Z-Y-X sequence
    ``C_nb = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.  Heading is clockwise from
    north in ``[0, 2*pi)``.  Innovations are ``predicted - measured``;
    angular innovations are wrapped to ``(-pi, pi]``.

Time
    ``t`` is the sample time in seconds on the host's monotonic timeline;
    ``src_ns`` is ``time.monotonic_ns()`` when the IMU sample a message
    derives from was received.  Cores compute from ``t`` only: they never
    read a clock.
"""

G0_M_S2 = 9.80665
"""Standard gravity, used for the accelerometer scale and as the gravity
magnitude in the navigation frame (the project's flat-earth model)."""

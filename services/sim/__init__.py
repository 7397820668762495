"""The simulated sensor board and GPS receiver (see ``truth``, ``motion``,
``scenarios``, ``compose`` (composed and random scenarios), ``sensors``,
``nmea`` and the board process ``python -m services.sim``)."""

"""The simulated sensor board and GPS receiver (see ``truth``, ``scenarios``,
``sensors``, ``nmea`` and the board process ``python -m services.sim``)."""

"""Recorder: the bus to rotating MCAP files, as a supervised service.

``files`` holds the file side (rotation, flush, write errors, retention) and
is driven with the receive times it is given; ``__main__`` is the service
shell that subscribes and reports.  The file layout is ``shared.recording``'s.
"""

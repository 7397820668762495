"""Foxglove bridge: the live bus as a Foxglove WebSocket server (foxglove-sdk).

A laptop with the Foxglove app opens ``ws://VEHICLE:8765`` and sees the
channels of ``ins export --foxglove`` live (``shared.export``), with
nothing of this project installed on it.
"""

from services import require

require("foxglove_bridge")

"""GTSAM fixed-lag smoother (README.md)."""

from services import require

require("smoother")

"""Maps built from sensor data along a trajectory."""

from visnav.maps.scan_points import scan_endpoints

__all__ = ["scan_endpoints"]

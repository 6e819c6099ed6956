"""Host-side sensing on real or simulated sensor data (camera frames, ...)."""

from .aruco import ArucoDetection, ArucoTracker, SensingError

__all__ = ["ArucoDetection", "ArucoTracker", "SensingError"]

"""Intel RealSense D415 driver over pyrealsense2 (imported lazily, inside the driver).

- settings: ``RealSenseSettings`` (built from the config by tso_app.cell)
- driver: ``RealSenseCamera`` (hardware.interfaces.Camera), live or playing a recording
- synthetic: D415-like recordings from numpy frames, written by the SDK itself
- errors: the driver's one-line faults
- ``python -m hardware.realsense --check``: the manual check on a real camera
"""

"""Real-hardware edges: cameras, ONNX detector and pose model, the G1 over unitree_sdk2.

Backends are not re-exported here, so importing ``sg.hardware`` pulls in no optional
dependency (onnxruntime, pyrealsense2, unitree_sdk2py); import the module you need.
"""

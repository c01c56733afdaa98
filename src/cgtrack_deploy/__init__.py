"""cgtrack-deploy: CGTrack from PyTorch to CPU edge devices.

This package's top level is torch-free: the runtime tracker needs only numpy, onnxruntime and OpenCV.
The torch-based parts are subpackages (models, export, benchmarks, training) imported only when used.
"""

__version__ = "0.1.0"

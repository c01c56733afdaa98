"""Measuring, below everything that measures: worker processes whose thread pools are sized before any library
loads (processes), the timing loop every speed figure of the package comes from and its statistics (timing), and
the machine the figures were taken on and the load beside them (environment). Torch-free, and importing none of
numpy, onnxruntime or torch at module level but the timing loop's numpy.
"""

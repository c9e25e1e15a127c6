"""nenv_train: trains NEnv's flow F and SIREN C on a prepared environment map and exports ONNX."""

__version__ = "0.1.0"

"""floorlp application: loading, the pipeline stages, the CLI, the viewer and the simulator."""

__version__ = "0.1.0"

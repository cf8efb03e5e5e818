"""wdn-control: learn pump ON/OFF pressure thresholds on an EPANET model."""

__version__ = "0.1.0"

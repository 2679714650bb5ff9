"""rolldesign: a compiler from a YAML vehicle spec to rollover-prevention controller artifacts."""

__version__ = "0.1.0"

"""vtp: visuo-tactile predictive models for soft robots."""

__version__ = "0.1.0"

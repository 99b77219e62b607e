"""SAMALM: multi-agent LLM actor-critic framework for social robot navigation."""

__version__ = "0.1.0"

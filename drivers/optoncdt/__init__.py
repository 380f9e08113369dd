"""Micro-Epsilon optoNCDT laser distance sensors on RS422 (docs/protocols/optoncdt.md)."""

"""LMI Gocator laser profile sensors over Ethernet (docs/protocols/gocator.md)."""

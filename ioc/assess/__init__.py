"""Judging a result: the certificate and the uncertainty (they re-solve through the method registry)."""

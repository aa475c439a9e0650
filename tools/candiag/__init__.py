"""`diffbot-can` commands, one module each, and their shared pieces (bits, format, source).

Imported as tools.candiag; run through the console script or `python -m tools.can_cli`.
"""

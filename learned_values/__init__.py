"""Value functions and policies: the exact grid DP and the ISAACS trainer (later issues)."""

__all__: list[str] = []

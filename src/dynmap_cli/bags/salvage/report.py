"""What a salvaging reader recovered and lost (every format's :class:`SalvageReport`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class SalvageReport:
    """What a salvaging reader recovered and lost."""

    path: str
    bytes_total: int = 0
    bytes_read: int = 0
    messages: int = 0
    chunks: int = 0
    chunks_skipped: list[str] = field(default_factory=list)
    skipped_bytes: list[str] = field(default_factory=list)
    stopped: str | None = None  # why reading stopped before the end, None if it reached the end
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)

"""NetHack sources: tty screens from live NLE play (and, later, ttyrec recordings)."""
from .screen import NETHACK_TTY_FIELDS, message_line, status_lines

__all__ = ["NETHACK_TTY_FIELDS", "message_line", "status_lines"]

"""NetHack sources: ttyrec recordings and the language read off the 24x80 tty screen.

``screen`` (the fields, the per-screen readers, ``language_fields`` for a batch), with ``status``
(the status-line parsers) and ``kernels`` (compiled passes over batches) beside it; ``layout``
and ``xlogfile`` find games and their outcomes; ``convert`` turns one game into one episode;
``recordings`` ingests recordings and ``nld`` the games of an nle.dataset database, on either
engine of ``ldd_data.parallel`` (local workers or Ray);
``record`` and ``policy`` play NLE to make recordings of our own. Live play as an environment is
``ldd_envs.nethack``, which reads its screens with the same functions.
"""
from .screen import NETHACK_TTY_FIELDS, message_line, status_lines

__all__ = ["NETHACK_TTY_FIELDS", "message_line", "status_lines"]

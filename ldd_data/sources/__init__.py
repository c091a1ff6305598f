"""Source readers: native files into ``Episode`` rows through the one writer.

``ttyrec`` (containers and terminal decoding) and ``nethack`` (screens, games, their ingest),
``touchdown`` and ``alfworld``; ``report`` is the ingest report they all write, ``tty`` the
24x80 screen geometry NetHack sources share. Environment rollouts are ingested by ``ldd_envs``
(``ldd_data`` never imports it).
"""

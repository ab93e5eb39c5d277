"""Text settings read at the process edges (KEY=VALUE words, flags, files) as typed configs."""

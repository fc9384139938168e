"""`physkel view`: the live web viewer (server.py) and the page it serves (static/)."""

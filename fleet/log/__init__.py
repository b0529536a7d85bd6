"""MCAP logs: the one writer, the one reader, and what is read from them (integrity, columns, series)."""

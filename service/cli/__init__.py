"""The `drift` command line: `main.py` parses and runs a command; the offline evaluation
(`evaluate.py`) and the stream replay (`stream.py`) are their own modules."""

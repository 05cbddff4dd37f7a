"""The shipped tools: one ``vinebench.tool/1`` JSON file each (read by :func:`control.tool_spec.load_tool`)."""

"""Live changes to a running loop: the key table, the control socket server and its client."""

"""How parts run: executors (serial, process pool, Ray) behind one protocol."""

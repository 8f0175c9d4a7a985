"""Mission files: the one TOML reader, its validated dataclasses, physical bounds and the memory budget."""

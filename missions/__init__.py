"""Missions: files/ (mission files), ec/ (the EC algorithm), run/ (flying them), review/ and cli/ (the commands)."""

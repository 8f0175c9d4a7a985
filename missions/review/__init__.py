"""Log review that needs the mission model: replay of the estimate, the paper's figures."""

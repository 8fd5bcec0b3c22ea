"""The paper's own figures, Table 1 and its reproduction (Nash, Pangborn, Jain)."""

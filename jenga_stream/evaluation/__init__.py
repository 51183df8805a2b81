"""The paper's evaluation protocol: pose errors, matching, AP, selection strategies, tables."""

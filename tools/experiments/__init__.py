"""The paper's experiments over the bus (issue 7): scenarios, metrics, figures, report."""

"""The paper's study: scenario runs, verification, report, plots, the paper's figures, benchmark."""

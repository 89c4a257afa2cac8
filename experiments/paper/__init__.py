"""The paper's experiments: scenes, targets, calibration, tables, report and figures."""

"""What a run leaves: results (summary.json, timeseries.nc), replay, plots, printed reports."""

"""What users write and read: scenario files, [sim] settings, result files and summaries."""

"""Files and folders: atomic writes, config files and their schema, result columns, results folders,
run metadata."""

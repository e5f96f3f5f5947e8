"""One module per state of the cell machine; each knows only the services it is handed."""

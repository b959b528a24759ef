"""The data: the records (:mod:`.model`), the file and table formats, the dataset, scaling, simulation, scenarios."""

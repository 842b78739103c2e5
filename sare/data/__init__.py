"""Fragment sets, preprocessing into query batches, dataset generation and formats."""

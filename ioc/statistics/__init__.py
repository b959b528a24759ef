"""What the data reduce to: window moments, the noise, the gain, the block statistics (in memory or streamed)."""

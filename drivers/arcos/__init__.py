"""ActivMedia ARCOS motor board (AmigoBot, Pioneer 3-DX): packets, driver, probe."""

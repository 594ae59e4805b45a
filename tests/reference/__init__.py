"""Earlier implementations kept as references for bit-for-bit tests."""

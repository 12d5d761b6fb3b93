"""The simulated EXO-UL8-class arm and its operator, and the paper's experiment on them."""

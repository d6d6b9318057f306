"""The study: `hfojax reproduce`, the paper's Table 1 trained, tested and reported."""

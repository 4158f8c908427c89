"""The paper's four experiments (Tables 1-4) on a seeded participant split: `tidysim evaluate`."""

"""What tests and benchmarks share: the live API and PostgreSQL databases (`api`, `postgres`),
server processes and load (`harness`, `workload`), the browser driver and study builders
(`driver`, `flood`, `model_study`, `own_study`)."""

"""The closed loop without processes: the allocation adapters, the step-by-step headless run
and its compiled twin. The live core takes its allocation from here; the studies run here."""

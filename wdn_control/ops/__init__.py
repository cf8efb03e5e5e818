"""Operations: one function per job, where evaluations run, the store, the nightly job."""

"""What runs showed: the results ledger and the reports made from it and from run folders.

    ledger    one finished run per seed as a cell of `results/`: request, configs, evaluations, summary
    suites    the ledger's current cells by suite, task and run, in the paper's column order
    stats     IQM, optimality gap, probability of improvement, bootstrap CIs, mean learning curves
    tables    markdown and LaTeX tables, and the suites' tables of scores, aggregates and Q levels
    runs      run folders (`bosa train`, `bosa sweep` output) grouped over seeds
    figures   learning curves and the paper's figures, as PNGs
    reports   report.md, report.tex and the PNGs, of run folders and of each suite
    readme    the README's results block, rendered from the ledger
"""

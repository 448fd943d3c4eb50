"""The reproduction study: sweep files -> Tune experiments -> the paper's tables and plots.

Not built yet (issue 7); the environments, reward models and the reward service it runs on are in
the `tadpol` package.
"""

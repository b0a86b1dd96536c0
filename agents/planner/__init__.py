"""pneurob.agents.planner"""

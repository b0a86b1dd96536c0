"""pneurob.agents.fusion"""

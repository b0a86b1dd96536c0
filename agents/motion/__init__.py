"""pneurob.agents.motion"""

"""pneurob.agents.camera"""

"""pneurob.agents"""

"""pneurob.sim"""

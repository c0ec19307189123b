"""Moto models: the Latent Motion Tokenizer and Moto-GPT."""

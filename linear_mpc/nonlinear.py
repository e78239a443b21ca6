__all__ = ['NonlinearMPC', 'SuccessiveLinearizationMPC']
NonlinearMPC = SuccessiveLinearizationMPC = None

"""The fixtures of the policy-graph tests."""
import pytest

from tests.helpers import POLICIES


@pytest.fixture(scope="session")
def compliance_report():
    """The report page of policies/compliance (for the page's tests and the browser's)."""
    from momdp_gen.formats.policy import appl as appl_policy
    from momdp_gen.load import load_model
    from momdp_gen.policygraph import report
    return report.build(load_model(POLICIES / "compliance.pomdpx"), appl_policy.read(POLICIES / "compliance.policy"),
                        "compliance.pomdpx", "compliance.policy")

"""The distributed runtime: every robot its own process, talking over Zenoh along a chain.

Modules (one job each)::

    transport     the only module importing zenoh: sessions, pub/sub, liveliness, asyncio bridge
    keys          the key-expression schema of one run namespace (samalm/<run>/...)
    messages      versioned msgspec wire messages and the strict codec with drop counters
    chain         pure chain order (leader = lowest alive id, then nearest neighbour) and
                  whom a message goes to next, up or down
    agent         one robot's world model, actor and local critic; the leader's planner
    leader        what the leader does in a step (rounds, global critic, fusion, decision)
    step_state    what a robot holds about its step and that step's rounds
    robot_node    one robot: the chain protocol it speaks (the node, pure of the command line)
    detail_merge  a proposal's prompt and answer: split off at the robot, merged at the simulator
    pacing        which steps start a decision, a decision's budget, and what gives it more
    command_age   real time: whether a robot's newest command is still young enough to execute
    robot_role    `samalm robot`: one robot process (flags, its LLM client and transport)
    sim_node      the simulator node: lock-step and real-time stepping, the episode's record
    sim_batch     the simulator process's episodes in turn: each record, then its result
    sim_role      `samalm sim`: the simulator process (flags, seeds, record paths)
    router_role   `samalm router`: a Zenoh router
    launcher      LocalStack (router + LLM) and run_episode (sim + robots of one episode)
    up            `samalm up`: the main job on one machine
    procs         child processes, ports and signals
    common_args   the flags and environment variables every role takes

Environment (flags override it): SAMALM_RUN, SAMALM_CONNECT, SAMALM_LISTEN, SAMALM_ZENOH_MODE,
SAMALM_ROBOT_ID, SAMALM_LLM_URL, and the password variable named by ``zenoh.password_env``.
"""

"""What every layer of the EXO-UL8 stack shares: the bottom package.

Pure (no ROS; importable by the simulation's fast path and the tools):

* :mod:`.names`: the joints and F/T sensors by name, ``joint_vector``;
* :mod:`.topics`: topic names and their QoS as data (the latched safety stop once);
* :mod:`.params`: one parameter table shape (:class:`~.params.Param`), its
  validation and its Markdown docs;
* :mod:`.contract`: the nodes, their topics and services as data (the README's tables);
* :mod:`.messages`: a message's stamp [ns] and wrench as numbers;
* :mod:`.numeric`: ``clip`` for the 1 kHz path (np.clip's values, not its wrapper);
* :mod:`.files`: files a package ships (its ROS share directory, else the source tree);
* :mod:`.shutdown`: SIGINT and SIGTERM as a stop request.

ROS glue (rclpy):

* :mod:`.ros`: descriptors, ``declare_table``, parameter results, QoS profiles;
* :mod:`.executor`: every node's ``main()`` (``run_node``) and the spin loop.
"""
